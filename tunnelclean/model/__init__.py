"""RandLA-Net segmentation (and its Point Transformer variant), training and inference."""
