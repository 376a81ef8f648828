"""Typed parameters (one pydantic model per flow), Parquet table schemas and the class-code table.
Data only: the logic that uses them lives in the core (``tunnelclean``). Installed as
``tunnelclean_schemas``."""

if __name__ != "tunnelclean_schemas":
    # imported by its folder name (from the repository root) it would be a second copy of
    # every module and class beside the installed one
    raise ImportError(f"import tunnelclean_schemas, not {__name__}: the schemas/ folder is installed "
                      "under that name (pip install -e . from the repository root)")
