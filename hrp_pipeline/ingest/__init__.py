"""The ``ingest`` stage: clips from a source (synthetic, a video folder, Ego4D) into ``data/clips``."""
