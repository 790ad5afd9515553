# Params of every stage. dvc.yaml lists, per stage, exactly the keys it reads, so that changing
# one re-runs exactly what it affects. Paths are relative to this file's folder.

# The label horizon k (frames): the hand label of frame t is the wrist at t + k. ingest drops
# clips with at most k frames; extract reads it too.
future_offset: 30

# Threads each process computes with: auto (the cores this process may use, divided by the worker
# processes that share them; HRP_PIPELINE_JOBS=N when N pipelines share the machine, e.g.
# `dvc queue start -j N`) or a number per process (never above the cores).
threads: auto

ingest:
  source: synthetic        # synthetic | sim_play | video_dir | ego4d (one source; see sources for a mix)
  sources: []              # a mix instead, e.g. [{source: synthetic, share: 0.5}, {source: sim_play, share: 0.5}]:
                           #   shares add up to 1; mix_clips clips in all, share * mix_clips from each (a
                           #   generated source makes that many, ignoring its n_clips; a listed one keeps
                           #   the first that many). [] = the one `source` above
  mix_clips: 32            # clips in all when mixing sources
  fps: 10                  # frames kept per second of video
  frame_size: [128, 128]   # [height, width] of stored frames (videos are resized, not cropped)
  workers: 2               # processes for video_dir / ego4d decoding and sim_play rendering (same output for any number)
  frame_codec: lossless    # how data/clips/frames.zarr stores frames: lossless (Blosc/zstd) | jpeg (4:4:4, 4-5x
                           #   smaller, not bit exact; measured effect on the labels: docs/real-data.md, section 4)
  frame_quality: 95        # frame_codec jpeg: JPEG quality 1..100
  synthetic:               # the embedded default: generated clips with exact ground truth
    style: realistic       # realistic (real photos as tables, any skin tone, lighting, blur, codec) | procedural
    backgrounds: ""        # realistic: a folder of your own images as tables ("" = photos bundled with scikit-image/-learn)
    lighting: 1.0          # realistic: scale of lighting changes within a clip (0: off)
    motion_blur: 1.0       # realistic: scale of motion blur (0: off)
    codec: mp4v            # realistic: mp4v | jpeg | none, a real encode/decode round trip
    codec_quality: 30      # realistic, codec jpeg: JPEG quality 1..100
    n_clips: 16
    frames_per_clip: 64
    seed: 0
    p_no_contact: 0.1      # share of clips where the hand never touches the object
    p_fixed_contact: 0.25  # share of contact clips where the object is fixed (100DOH state 4)
    camera_motion: 1.0     # scale of the random per-frame camera motion (0: static camera)
    noise_std: 2.0         # sensor noise, grey levels
  sim_play:                # human play in MetaWorld's scenes (MuJoCo hand + forearm; exact ground truth):
                           #   a small controlled stand-in for human video, not Ego4D (docs/data.md)
    n_clips: 10
    frames_per_clip: 64
    seed: 0
    tasks: [assembly-v3, bin-picking-v3, button-press-topdown-v3, drawer-open-v3, hammer-v3]  # the scenes
    p_no_contact: 0.1      # share of clips where the hand stops short of the object
    camera_motion: 1.0     # scale of the head-like camera motion (0: still camera)
    codec: mp4v            # mp4v | jpeg | none, a real encode/decode round trip
    codec_quality: 30      # codec jpeg: JPEG quality 1..100
  video_dir:               # any folder of videos OpenCV decodes
    path: ""
    clips_csv: ""          # optional CSV: video,start_sec,end_sec[,clip_id]; "" = one clip per video
  ego4d:                   # an Ego4D download: clips = FHO narrated-action intervals
    root: ""
    annotations: ""        # "" = <root>/v2/annotations/fho_main.json
    video_subdir: v2/full_scale

detect:
  detector: classical      # classical | doh | doh_arrays | epic_hoa | truth (synthetic/sim_play ground truth: a reference)
  workers: 2               # worker processes
  cache_dir: .cache/detect # per-clip cache, kept across `dvc repro` runs (see docs/detections.md)
  max_hand_box_share: 0.5  # any detector: a hand box over this share of the frame is dropped (counted)
  max_implausible_share: 0.2  # more frames with implausible detections: warning (`detect --strict`: error)
  classical:               # colour-segmentation detector (default for the synthetic source)
    max_hands: 2
    min_hand_area: 0.01    # share of the frame a skin component needs to be a hand
    hand_length_ratio: 1.6 # wrist-to-fingertip length / widest cross-section (palm with thumb)
    min_object_saturation: 130  # HSV saturation (0-255) of object pixels
    min_object_area: 0.01  # share of the frame an object candidate needs
    contact_margin_px: 2
    min_contact_area: 0.001  # share of the frame the hand-object overlap needs to be contact
    max_skin_share: 0.5    # a frame with more skin than this: cannot tell, skipped (counted)
    max_hand_area: 0.3     # share of the frame a hand with its forearm may cover
    max_object_area: 0.25  # share of the frame an object candidate may cover
    min_model_frames: 5    # frames with plausible hands needed to learn the clip's skin colour
    bootstrap: clusters    # none | clusters: seed hands from colour clusters where the boxes see skin everywhere
    max_size_change: 0.3   # seed-cluster hands: box area may differ this much from the clip's median
    max_breadth_change: 0.15  # a hand's breadth may differ this much from the clip's median (merged with an object, broken up)
  doh:                     # the public 100DOH model run here (docs/real-data.md: where to get the checkpoint)
    checkpoint: models/doh/faster_rcnn_1_8_132028.pth
    device: auto           # auto (cuda when available) | cpu | cuda
    batch_size: 4          # frames per forward pass
    autocast: none         # none | bf16 | fp16: half precision on a GPU
    hand_threshold: 0.5
    object_threshold: 0.5
    scale: 600             # shorter side the model sees (the demo's); longer side at most max_size
    max_size: 1000
    rois: 300              # proposals per frame (the demo's); the RoI head's cost grows with it
    save_arrays: ""        # folder: also write <clip_id>.npz for detector doh_arrays ("" = no)
    wrists: ""             # folder of <clip_id>.wrist.npz hand keypoints ("" = hand-box centres)
  doh_arrays:              # outputs of the public 100DOH detector, one <clip_id>.npz per clip
    path: ""
    hand_threshold: 0.5
    object_threshold: 0.5
  epic_hoa:                # EPIC-KITCHENS-100 detections, one <video_id>.pkl per video
    path: ""
    video_fps: 50.0
    hand_threshold: 0.5
    object_threshold: 0.5

extract:                   # affordance labels; future_offset (top level) is the hand-label horizon
  contact_modes: 5         # GMM components of the contact label (10 numbers)
  min_contact_points: 10   # fewer contact points: contact label masked
  contact_search_frames: 5 # first touch a graze: take the points from up to 5 frames later
  smoothing_window: 7      # Savitzky-Golay window (odd, frames) for the hand tracks
  smoothing_polyorder: 2
  max_wrist_jump: 0.05     # a detected wrist this far (share of the width) from its neighbours' median is dropped
  contact_label_frames: before_contact  # before_contact (t < first contact, as the paper) | all
  sample_frames: labelled  # labelled (rows with at least one label) | all
  frame_stride: 1          # every n-th frame becomes a sample
  rows_per_shard: 50000
  workers: 2
  seed: 0                  # GMM initialisation
  homography:              # SIFT on the background (hands and active objects masked out)
    ratio: 0.7             # Lowe ratio test
    ransac_px: 4.0         # RANSAC reprojection threshold
    min_inliers: 15        # fewer: no homography, and every label needing it is masked
    max_features: 0        # SIFT features per frame (0: all)
    mask_margin_px: 4      # margin around masked boxes
    max_chain: 60          # longest chain of frame-to-frame homographies composed
    low_texture_contrast: 0.01  # a pair without a homography at SIFT's contrast 0.04 tries again at this (0: off):
                           #   plain tables (MetaWorld's wood: 44% -> 97% of sim_play's pairs, docs/data.md)
  coverage:                # when labels degrade (docs/data.md): per-clip table data/labels/clips.parquet
    min_homography_share: 0.9  # of all consecutive frame pairs: below, a warning (`extract --strict`: error)
    min_hand_coverage: 0.5     # hand labels / frames that could have one: below, a warning
    degraded_factor: 0.5       # a clip below this x the run's median is listed as degraded, with its reason

# HRP loss weights (paper: 0.005, 0.5, 0.05) and which weights fine-tune (layernorm | all):
# top-level so that `dvc exp run -S lambda_hand=0` works as typed.
lambda_ct: 0.005
lambda_hand: 0.5
lambda_obj: 0.05
finetune_scheme: layernorm

# Seeds of the robot side: one policy per (encoder, task, seed), each evaluated on its own
# sim.eval_episodes starts; success ± standard error pools seeds x episodes. More seeds:
# `dvc exp run -S 'seeds=[0,1,2]'` (only the new seeds' policies train).
seeds: [0]

encoder:                   # the base encoder HRP starts from (stage base_encoder -> models/base)
  init: mae                # mae (pre-train here on the ingested frames) | random | checkpoint
  arch: tiny               # ViT-Ti/16 | small | base, for mae and random
  image_size: 112
  checkpoint: ""           # init checkpoint: a public checkpoint file ...
  format: ""               # ... and its layout: mae | vc1 | mvp | dino | hrp | clip | timm | hf | native
  seed: 0
  bf16: auto               # bf16 autocast: auto (where the device has native bf16: AMX, AVX512-BF16, CUDA;
                           #   fp32 elsewhere, 5-20x faster there) | true | false (hrp_pipeline/precision.py)
  pool: grid2kp            # how the embedding is read from the final tokens, for HRP's heads and the policies
                           #   alike: cls (the paper's) | mean (of the patch tokens) | grid2 (patch tokens per
                           #   2x2 quadrant, 4x wider: keeps where things are) | grid2kp (grid2 + each
                           #   channel's spatial soft-argmax, 6x wider: the one under which pre-training
                           #   beats a random-init encoder; docs/experiments.md)
  mae:                     # the standard MAE recipe, at small scale
    steps: 1000            # 200 before 2026-12-25: under the 16-component head 1,000 doubled pre-training's margin
                           #   over a random-init encoder on the image tasks in its screen (seeds 0-4; docs/experiments.md,
                           #   "A longer MAE under the 16-component head")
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

pretrain:                  # HRP fine-tuning (stage pretrain -> models/hrp)
  steps: 200
  batch_size: 32
  lr: 0.001                # Adam
  image_size: 0            # 0: the base encoder's
  seed: 0
  bf16: auto               # auto | true | false, as encoder.bf16
  head_hidden: 256
  augment: true            # brightness/contrast jitter and blur (labels are positions: no crops)
  loader_workers: 0        # processes reading the next batches' frames ahead (0: in the training process;
                           #   a GPU needs about its images/s / 300 of them, docs/real-data.md section 4)
  checkpoint_every: 50
  log_every: 10

sim:                       # MetaWorld v3 (CortexBench protocol, docs/reference.md section 7)
  tasks: [assembly-v3, bin-picking-v3, hammer-v3]  # the three a policy without the image cannot solve; the
                           #   paper's five add button-press-topdown-v3 and drawer-open-v3, where no image reaches
                           #   0.4-0.7 and random features do as well as pre-trained ones (docs/experiments.md,
                           #   "The default's tasks")
  camera: top_cap2         # the CortexBench camera (added programmatically), or a stock camera
  image_size: 128          # rendered frames; the policy resizes them to the encoder's size
  demos_per_task: 10       # successful scripted-expert demos kept per task
  eval_episodes: 10        # evaluation rollouts per (encoder, task, seed), each up to sim.horizon steps
  eval_batch: 8            # envs stepping together per evaluation worker (same outcomes for any value)
  horizon: 500             # steps an evaluation episode may take (MetaWorld's max_path_length, the protocol's 500;
                           #   lower only for a quick look: it changes the success rates)
  references: [proprio, pose]  # reference policies from the same starts: proprio (no image: the floor) | pose
                           # (the true object and goal pose from the MuJoCo state, privileged: the ceiling) |
                           # random (random-init encoder; in the study preset, docs/experiments.md)
  seed: 0
  workers: 2               # demos and evaluation worker processes (same outputs for any number)

probe:                     # what each embedding knows: ridge read-outs of object, goal and hand position
  folds: 5                 # cross-validated by episode (never by frame), penalty chosen inside each split
  alphas: [0.1, 1.0, 10.0, 100.0, 1000.0, 10000.0]
  frame_stride: 4          # every n-th demo frame (neighbours are nearly the same picture; 2: twice the time)

policy:                    # behaviour cloning (docs/reference.md section 6), one policy per (encoder, task, seed)
  encoder_mode: frozen     # frozen (CPU default, CortexBench: embeddings cached) | finetune (the paper)
  steps: 2000
  batch_size: 64
  lr: 0.001                # Adam. The paper's 1e-4 is for its 50K steps: at these 2,000 it undertrains (true-pose
                           #   ceiling 0.62 -> 0.67-0.75 on the image tasks with 1e-3; docs/experiments.md, "The BC learning rate")
  weight_decay: 0.0001
  hidden: [512, 512]
  dropout: 0.2
  embed_dropout: 0.0       # dropout on the image embedding's columns as the head reads them (not proprio, not the
                           #   pose reference's): a ridge-like penalty (0: none, the paper's head; docs/experiments.md)
  embed_components: 16     # frozen mode: the head reads the image embedding's first k principal components (of the
                           #   standardised columns), fitted on the policy's own demo embeddings (0: the whole
                           #   embedding, the paper's head; 16 lifts the image tasks 0.23 -> 0.36: docs/experiments.md)
  modes: 5                 # GMM modes
  augment: true            # random resized crop + blur (finetune mode)
  frozen_copies: 0         # frozen mode: also embed each demo frame this many times augmented (crop + blur),
                           #   one of its 1 + frozen_copies embeddings drawn per sample and step (0: none;
                           #   docs/experiments.md, "Encoders above the blind floor")
  bf16: auto               # finetune mode: autocast; auto | true | false, as encoder.bf16
  embed_bf16: auto         # frozen mode: demos and live frames embedded with bfloat16 weights (auto | true | false)
  log_every: 100
  checkpoint_every: 1000
  workers: 3               # processes training one stage's task policies at once (same policies for any number):
                           #   on 2 cores 3 finish 3 tasks in 1.5 policies' time instead of 2, 5 in 2.5 instead of 3
                           #   (docs/stages.md, "Run time")
