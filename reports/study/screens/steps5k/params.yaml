future_offset: 30
threads: auto
ingest:
  source: synthetic
  sources: []
  mix_clips: 32
  fps: 10
  frame_size:
  - 128
  - 128
  workers: 2
  frame_codec: lossless
  frame_quality: 95
  synthetic:
    style: realistic
    backgrounds: ''
    lighting: 1.0
    motion_blur: 1.0
    codec: mp4v
    codec_quality: 30
    n_clips: 16
    frames_per_clip: 64
    seed: 0
    p_no_contact: 0.1
    p_fixed_contact: 0.25
    camera_motion: 1.0
    noise_std: 2.0
  sim_play:
    n_clips: 10
    frames_per_clip: 64
    seed: 0
    tasks:
    - assembly-v3
    - bin-picking-v3
    - button-press-topdown-v3
    - drawer-open-v3
    - hammer-v3
    p_no_contact: 0.1
    camera_motion: 1.0
    codec: mp4v
    codec_quality: 30
  video_dir:
    path: ''
    clips_csv: ''
  ego4d:
    root: ''
    annotations: ''
    video_subdir: v2/full_scale
detect:
  detector: classical
  workers: 2
  cache_dir: .cache/detect
  max_hand_box_share: 0.5
  max_implausible_share: 0.2
  classical:
    max_hands: 2
    min_hand_area: 0.01
    hand_length_ratio: 1.6
    min_object_saturation: 130
    min_object_area: 0.01
    contact_margin_px: 2
    min_contact_area: 0.001
    max_skin_share: 0.5
    max_hand_area: 0.3
    max_object_area: 0.25
    min_model_frames: 5
    bootstrap: clusters
    max_size_change: 0.3
    max_breadth_change: 0.15
  doh:
    checkpoint: models/doh/faster_rcnn_1_8_132028.pth
    device: auto
    batch_size: 4
    autocast: none
    hand_threshold: 0.5
    object_threshold: 0.5
    scale: 600
    max_size: 1000
    rois: 300
    save_arrays: ''
    wrists: ''
  doh_arrays:
    path: ''
    hand_threshold: 0.5
    object_threshold: 0.5
  epic_hoa:
    path: ''
    video_fps: 50.0
    hand_threshold: 0.5
    object_threshold: 0.5
extract:
  contact_modes: 5
  min_contact_points: 10
  contact_search_frames: 5
  smoothing_window: 7
  smoothing_polyorder: 2
  max_wrist_jump: 0.05
  contact_label_frames: before_contact
  sample_frames: labelled
  frame_stride: 1
  rows_per_shard: 50000
  workers: 2
  seed: 0
  homography:
    ratio: 0.7
    ransac_px: 4.0
    min_inliers: 15
    max_features: 0
    mask_margin_px: 4
    max_chain: 60
    low_texture_contrast: 0.01
  coverage:
    min_homography_share: 0.9
    min_hand_coverage: 0.5
    degraded_factor: 0.5
lambda_ct: 0.005
lambda_hand: 0.5
lambda_obj: 0.05
finetune_scheme: layernorm
seeds:
- 0
- 1
- 2
- 3
- 4
encoder:
  init: mae
  arch: tiny
  image_size: 112
  checkpoint: ''
  format: ''
  seed: 0
  bf16: auto
  pool: grid2kp
  mae:
    steps: 200
    batch_size: 32
    lr: 0.0005
    warmup_steps: 20
    weight_decay: 0.05
    mask_ratio: 0.75
    decoder_dim: 128
    decoder_depth: 2
    decoder_heads: 4
    norm_pix_loss: true
    min_crop_scale: 0.5
    checkpoint_every: 50
    log_every: 10
pretrain:
  steps: 200
  batch_size: 32
  lr: 0.001
  image_size: 0
  seed: 0
  bf16: auto
  head_hidden: 256
  augment: true
  loader_workers: 0
  checkpoint_every: 50
  log_every: 10
sim:
  tasks:
  - assembly-v3
  - bin-picking-v3
  - hammer-v3
  camera: top_cap2
  image_size: 128
  demos_per_task: 10
  eval_episodes: 12
  eval_batch: 8
  horizon: 500
  references:
  - proprio
  - pose
  - random
  seed: 0
  workers: 2
probe:
  folds: 5
  alphas:
  - 0.1
  - 1.0
  - 10.0
  - 100.0
  - 1000.0
  - 10000.0
  frame_stride: 4
policy:
  encoder_mode: frozen
  steps: 5000
  batch_size: 64
  lr: 0.001
  weight_decay: 0.0001
  hidden:
  - 512
  - 512
  dropout: 0.2
  modes: 5
  augment: true
  frozen_copies: 0
  bf16: auto
  embed_bf16: auto
  log_every: 100
  checkpoint_every: 1000
  workers: 2
