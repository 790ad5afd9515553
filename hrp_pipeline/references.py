"""The reference policies' names, in one home that imports nothing (so that the torch-free modules
of evaluation and the params can read them as the policy trainer does).

A reference policy is an evaluation row that shows what any encoder adds
(:mod:`hrp_pipeline.policy.train` trains them): ``proprio``, no image at all (the floor);
``random``, a random-init encoder of the base's architecture; ``pose``, the true object and goal
pose from the MuJoCo state instead of an image (privileged: the ceiling).
"""

REFERENCES = ("proprio", "random", "pose")

#: The references that read no image: they load no encoder, and their rollouts step without
#: rendering, a fraction of an image policy's cost.
WITHOUT_ENCODER = ("proprio", "pose")
