"""Files in and out: atomic writes, images (PNG, EXR), meshes and JSON."""
