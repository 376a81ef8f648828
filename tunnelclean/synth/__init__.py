"""Synthetic labelled tunnels (the method's Table 1 and past it): profiles, alignments, cavities,
noise clusters, ancillary components and known deformation; one LAZ + JSON sidecar per sample."""
from tunnelclean.synth.generator import SyntheticTunnel, generate, resolve
from tunnelclean.synth.writer import sample_seed, write_sample, generate_sample

__all__ = ["SyntheticTunnel", "generate", "resolve", "write_sample", "generate_sample", "sample_seed"]
