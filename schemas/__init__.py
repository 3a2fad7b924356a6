"""Data contracts of the RL-MACRO suite: session format version 1 (manifest, tables, MCAP topics),
the paper rig's constants, and the session reader. Imports nothing of the project."""

from .manifest import (
    FORMAT_VERSION,
    MANIFEST_NAME,
    Manifest,
    SessionFormatError,
    UnsupportedVersionError,
    load_manifest,
    sha256_file,
    write_json_atomic,
)
from .reader import Session, open_session
from .tables import TABLES

__all__ = [
    "FORMAT_VERSION", "MANIFEST_NAME", "Manifest", "Session", "SessionFormatError", "TABLES",
    "UnsupportedVersionError", "load_manifest", "open_session", "sha256_file", "write_json_atomic",
]
