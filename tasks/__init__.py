"""Thin Prefect tasks: each calls tunnelclean and passes on small records (paths, counts, hashes)."""
