"""The behaviour-cloning policy: a GMM head, image augmentation, and the policy module.

    from hrp_pipeline.policy import BCPolicy, bc_loss
    policy = BCPolicy(encoder.out_dim, encoder=encoder, finetune_encoder=True)
    policy.fit_normaliser(proprio, actions)
    train_loop(policy, optimizer, make_batch, bc_loss, loop)     # batches: image, proprio, action
    action = policy.act({"image": frame, "proprio": proprio})    # (4,) float32 in [-1, 1]
"""

from hrp_pipeline.policy.augment import AugmentConfig, augment, blur_kernel_size, gaussian_blur, random_resized_crop
from hrp_pipeline.policy.gmm import SAMPLE_MODES, GMMHead, GMMParams
from hrp_pipeline.policy.policy import (
    ACTION,
    ACTION_BOUNDS,
    AUG_SEED,
    EMBEDDING,
    IMAGE,
    PROPRIO,
    BCPolicy,
    augment_seeds,
    bc_loss,
    images_to_float,
)

__all__ = [
    "ACTION", "ACTION_BOUNDS", "AUG_SEED", "EMBEDDING", "IMAGE", "PROPRIO", "SAMPLE_MODES",
    "AugmentConfig", "BCPolicy", "GMMHead", "GMMParams", "augment", "augment_seeds", "bc_loss",
    "blur_kernel_size", "gaussian_blur", "images_to_float", "random_resized_crop",
]
