"""Thin Prefect tasks: each calls tunnelclean and passes on small records (paths, counts, hashes).
Installed as ``tunnelclean_tasks``."""

if __name__ != "tunnelclean_tasks":
    # imported by its folder name (from the repository root) it would be a second copy of
    # every module and class beside the installed one
    raise ImportError(f"import tunnelclean_tasks, not {__name__}: the tasks/ folder is installed "
                      "under that name (pip install -e . from the repository root)")
