"""Synthetic appearance and (later) datasets of clothed people."""
