"""Typed parameters (one pydantic model per flow), Parquet table schemas and the class-code table.
Data only: the logic that uses them lives in the core (``tunnelclean``)."""
