"""The shipped data, installed as ``tunnelclean_data``: generator presets (``configs/``) and the
trained models with their training records (``models/``). Only files, no code."""
from pathlib import Path

#: This folder: the repository's data/ in a source checkout or an editable install, the
#: installed package's folder otherwise.
DATA_DIR = Path(__file__).resolve().parent
