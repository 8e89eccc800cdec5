"""Moved to :mod:`diffav.nn.parser` (registration uses the garment parser too, and it is a
network like the completion ones). Kept for old imports."""

from diffav.nn.parser import (  # noqa: F401  re-export
    CROP,
    FORMAT,
    GarmentParser,
    ParserConfig,
    ParserNet,
    crop_box,
    crop_matrix,
    crop_person,
    miou,
    network_input,
    shipped_parser_path,
)
