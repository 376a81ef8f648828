"""Figures and tables for engineers: cross-section fits, profiles along chainage, comparisons."""
