"""Typed parameters (one pydantic model per flow), Parquet table schemas and the class-code table."""
from schemas.classes import CLASS_CODES, SCHEMES, ClassScheme, get_scheme

__all__ = ["CLASS_CODES", "SCHEMES", "ClassScheme", "get_scheme"]
