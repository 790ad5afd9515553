"""The ``detect`` stage: per-frame hand-object detections (100DOH conventions), cached per clip."""
