"""The shipped subject files (package data): ``default.toml``, the subject ``"default"`` names."""

from pathlib import Path

__all__ = ["default_subject_path"]


def default_subject_path() -> Path:
    """The shipped ``subjects/default.toml``."""
    return Path(__file__).resolve().parent / "default.toml"
