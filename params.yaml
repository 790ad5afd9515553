# Params of every stage. dvc.yaml lists, per stage, exactly the keys it reads, so that changing
# one re-runs exactly what it affects. Paths are relative to this file's folder.

# The label horizon k (frames): the hand label of frame t is the wrist at t + k. ingest drops
# clips with at most k frames; extract reads it too.
future_offset: 30

ingest:
  source: synthetic        # synthetic | video_dir | ego4d
  fps: 10                  # frames kept per second of video
  frame_size: [128, 128]   # [height, width] of stored frames (videos are resized, not cropped)
  synthetic:               # the embedded default: procedural clips with ground truth
    n_clips: 16
    frames_per_clip: 64
    seed: 0
    p_no_contact: 0.1      # share of clips where the hand never touches the object
    p_fixed_contact: 0.25  # share of contact clips where the object is fixed (100DOH state 4)
    camera_motion: 1.0     # scale of the random per-frame camera motion (0: static camera)
    noise_std: 2.0         # sensor noise, grey levels
  video_dir:               # any folder of videos OpenCV decodes
    path: ""
    clips_csv: ""          # optional CSV: video,start_sec,end_sec[,clip_id]; "" = one clip per video
  ego4d:                   # an Ego4D download: clips = FHO narrated-action intervals
    root: ""
    annotations: ""        # "" = <root>/v2/annotations/fho_main.json
    video_subdir: v2/full_scale
