"""Generated worlds: clips with exact ground truth, the sources ``ingest`` can make itself.

``synthetic`` (a plane scene with a drawn hand and object; the embedded default), ``sim_play``
(a MuJoCo hand in MetaWorld's scenes) and ``truth`` (the ground-truth layers both record).
docs/data.md says what each world can and cannot show.
"""
