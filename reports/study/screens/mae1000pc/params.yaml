detect:
  cache_dir: .cache/detect
  classical:
    bootstrap: clusters
    contact_margin_px: 2
    hand_length_ratio: 1.6
    max_breadth_change: 0.15
    max_hand_area: 0.3
    max_hands: 2
    max_object_area: 0.25
    max_size_change: 0.3
    max_skin_share: 0.5
    min_contact_area: 0.001
    min_hand_area: 0.01
    min_model_frames: 5
    min_object_area: 0.01
    min_object_saturation: 130
  detector: classical
  doh:
    autocast: none
    batch_size: 4
    checkpoint: models/doh/faster_rcnn_1_8_132028.pth
    device: auto
    hand_threshold: 0.5
    max_size: 1000
    object_threshold: 0.5
    rois: 300
    save_arrays: ''
    scale: 600
    wrists: ''
  doh_arrays:
    hand_threshold: 0.5
    object_threshold: 0.5
    path: ''
  epic_hoa:
    hand_threshold: 0.5
    object_threshold: 0.5
    path: ''
    video_fps: 50.0
  max_hand_box_share: 0.5
  max_implausible_share: 0.2
  workers: 2
encoder:
  arch: tiny
  bf16: auto
  checkpoint: ''
  format: ''
  image_size: 112
  init: mae
  mae:
    batch_size: 32
    checkpoint_every: 50
    decoder_depth: 2
    decoder_dim: 128
    decoder_heads: 4
    log_every: 10
    lr: 0.0005
    mask_ratio: 0.75
    min_crop_scale: 0.5
    norm_pix_loss: true
    steps: 1000
    warmup_steps: 20
    weight_decay: 0.05
  pool: grid2kp
  seed: 0
extract:
  contact_label_frames: before_contact
  contact_modes: 5
  contact_search_frames: 5
  coverage:
    degraded_factor: 0.5
    min_hand_coverage: 0.5
    min_homography_share: 0.9
  frame_stride: 1
  homography:
    low_texture_contrast: 0.01
    mask_margin_px: 4
    max_chain: 60
    max_features: 0
    min_inliers: 15
    ransac_px: 4.0
    ratio: 0.7
  max_wrist_jump: 0.05
  min_contact_points: 10
  rows_per_shard: 50000
  sample_frames: labelled
  seed: 0
  smoothing_polyorder: 2
  smoothing_window: 7
  workers: 2
finetune_scheme: layernorm
future_offset: 30
ingest:
  ego4d:
    annotations: ''
    root: ''
    video_subdir: v2/full_scale
  fps: 10
  frame_codec: lossless
  frame_quality: 95
  frame_size:
  - 128
  - 128
  mix_clips: 32
  sim_play:
    camera_motion: 1.0
    codec: mp4v
    codec_quality: 30
    frames_per_clip: 64
    n_clips: 10
    p_no_contact: 0.1
    seed: 0
    tasks:
    - assembly-v3
    - bin-picking-v3
    - button-press-topdown-v3
    - drawer-open-v3
    - hammer-v3
  source: synthetic
  sources: []
  synthetic:
    backgrounds: ''
    camera_motion: 1.0
    codec: mp4v
    codec_quality: 30
    frames_per_clip: 64
    lighting: 1.0
    motion_blur: 1.0
    n_clips: 16
    noise_std: 2.0
    p_fixed_contact: 0.25
    p_no_contact: 0.1
    seed: 0
    style: realistic
  video_dir:
    clips_csv: ''
    path: ''
  workers: 2
lambda_ct: 0.005
lambda_hand: 0.5
lambda_obj: 0.05
policy:
  augment: true
  batch_size: 64
  bf16: auto
  checkpoint_every: 1000
  dropout: 0.2
  embed_bf16: auto
  embed_components: 16
  embed_dropout: 0.0
  encoder_mode: frozen
  frozen_copies: 0
  hidden:
  - 512
  - 512
  log_every: 100
  lr: 0.001
  modes: 5
  steps: 2000
  weight_decay: 0.0001
  workers: 2
pretrain:
  augment: true
  batch_size: 32
  bf16: auto
  checkpoint_every: 50
  head_hidden: 256
  image_size: 0
  loader_workers: 0
  log_every: 10
  lr: 0.001
  seed: 0
  steps: 200
probe:
  alphas:
  - 0.1
  - 1.0
  - 10.0
  - 100.0
  - 1000.0
  - 10000.0
  folds: 5
  frame_stride: 4
seeds:
- 0
- 1
- 2
- 3
- 4
sim:
  camera: top_cap2
  demos_per_task: 10
  eval_batch: 8
  eval_episodes: 12
  horizon: 500
  image_size: 128
  references:
  - proprio
  seed: 0
  tasks:
  - assembly-v3
  - bin-picking-v3
  - hammer-v3
  workers: 2
threads: auto
