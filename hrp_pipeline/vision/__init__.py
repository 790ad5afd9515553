"""Classical vision building blocks: skin segmentation and friends."""
