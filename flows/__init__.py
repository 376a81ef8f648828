"""Prefect flows that only wire tasks: synthesize, train, denoise, sections, inspect, evaluate,
compare. Installed as ``tunnelclean_flows``."""

if __name__ != "tunnelclean_flows":
    # imported by its folder name (from the repository root) it would be a second copy of
    # every module and class beside the installed one
    raise ImportError(f"import tunnelclean_flows, not {__name__}: the flows/ folder is installed "
                      "under that name (pip install -e . from the repository root)")
