"""The canhil CAN network: ``canhil.dbc`` ships as package data."""

from pathlib import Path

DBC_PATH: Path = Path(__file__).with_name("canhil.dbc")
"""Path of the project DBC file, ``dbc/canhil.dbc``."""
