"""Data contracts of the RL-MACRO suite: session format version 1 (manifest, tables, MCAP topics),
the paper rig's constants, and the session reader. Imports nothing of the project."""

from importlib.metadata import PackageNotFoundError, version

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

try:
    SOFTWARE_VERSION = version("rl-macro")
except PackageNotFoundError:  # running from a source tree that is not installed
    SOFTWARE_VERSION = "0.1.0+source"

__all__ = [
    "FORMAT_VERSION", "MANIFEST_NAME", "SOFTWARE_VERSION", "Manifest", "Session", "SessionFormatError", "TABLES",
    "UnsupportedVersionError", "load_manifest", "open_session", "sha256_file", "write_json_atomic",
]
