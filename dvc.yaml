# The pipeline, in the order the data flows. Each stage is a `hrp-pipeline` command; it lists
# its own code under deps and exactly the params it reads.
stages:
  ingest:
    cmd: hrp-pipeline ingest --params params.yaml --out data/clips
    deps:
      - stages/ingest.py
      - hrp_pipeline/ingest
      - hrp_pipeline/sim/metaworld_env.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/data.py
      - hrp_pipeline/shards.py
      - hrp_pipeline/per_clip.py
      - hrp_pipeline/sim/__init__.py
      - hrp_pipeline/vision/__init__.py
      - hrp_pipeline/vision/skin.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/worlds
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
    params:
      - threads
      - future_offset
      - ingest
    outs:
      - data/clips
  detect:
    cmd: hrp-pipeline detect --params params.yaml --clips data/clips --out data/detections --metrics metrics/detect.json
    deps:
      - data/clips
      - stages/detect.py
      - hrp_pipeline/detect
      - hrp_pipeline/vision
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
      - hrp_pipeline/data.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/shards.py
      - hrp_pipeline/per_clip.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
    params:
      - threads
      - detect
    outs:
      - data/detections
    metrics:
      - metrics/detect.json:
          cache: false
  extract:
    cmd: hrp-pipeline extract --params params.yaml --clips data/clips --detections data/detections --out data/labels --metrics metrics/labels.json --qa metrics/labels_qa.json
    deps:
      - data/clips
      - data/detections
      - stages/extract.py
      - hrp_pipeline/extract
      - hrp_pipeline/images.py
      - hrp_pipeline/extract/smoothing.py
      - hrp_pipeline/detect/pipeline.py
      - hrp_pipeline/vision
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
      - hrp_pipeline/data.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/detect/__init__.py
      - hrp_pipeline/detect/base.py
      - hrp_pipeline/detect/metrics.py
      - hrp_pipeline/detect/types.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/shards.py
      - hrp_pipeline/per_clip.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
    params:
      - threads
      - future_offset
      - extract
    outs:
      - data/labels
    metrics:
      - metrics/labels.json:
          cache: false
      - metrics/labels_qa.json:
          cache: false
  base_encoder:
    cmd: hrp-pipeline base-encoder --params params.yaml --clips data/clips --out models/base --plots dvclive/base_encoder
    deps:
      - data/clips
      - stages/base_encoder.py
      - hrp_pipeline/encoders
      - hrp_pipeline/pretrain
      - hrp_pipeline/training.py
      - hrp_pipeline/precision.py
      - hrp_pipeline/images.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
      - hrp_pipeline/data.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/rendering.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
    params:
      - threads
      - encoder
    outs:
      - models/base
    plots:
      - dvclive/base_encoder/plots/metrics:
          x: step
          cache: false
  pretrain:
    cmd: hrp-pipeline pretrain --params params.yaml --base models/base --labels data/labels --clips data/clips --out models/hrp --plots dvclive/pretrain
    deps:
      - models/base
      - data/labels
      - data/clips
      - stages/pretrain.py
      - hrp_pipeline/encoders
      - hrp_pipeline/pretrain
      - hrp_pipeline/training.py
      - hrp_pipeline/precision.py
      - hrp_pipeline/images.py
      - hrp_pipeline/pretrain/dataset.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
      - hrp_pipeline/data.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/rendering.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
    params:
      - threads
      - pretrain
      - lambda_ct
      - lambda_hand
      - lambda_obj
      - finetune_scheme
    outs:
      - models/hrp
    plots:
      - dvclive/pretrain/plots/metrics:
          x: step
          cache: false
  demos:
    cmd: hrp-pipeline demos --params params.yaml --out data/demos
    deps:
      - stages/demos.py
      - hrp_pipeline/sim/__init__.py
      - hrp_pipeline/sim/config.py
      - hrp_pipeline/sim/demos.py
      - hrp_pipeline/sim/experts.py
      - hrp_pipeline/sim/metaworld_env.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/data.py
      - hrp_pipeline/references.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
    params:
      - threads
      - sim.tasks
      - sim.camera
      - sim.image_size
      - sim.demos_per_task
      - sim.seed
      - sim.workers
    outs:
      - data/demos
  # One stage per (encoder, seed): every task's policy, policy.workers at a time.
  train_policy:
    matrix:
      encoder: [base, hrp]
      seed: ${seeds}
    cmd: hrp-pipeline train-policy --params params.yaml --encoder models/${item.encoder} --seed ${item.seed} --demos data/demos --out models/policies/${item.encoder}/seed-${item.seed}
    deps:
      - models/${item.encoder}
      - data/demos
      - stages/train_policy.py
      - hrp_pipeline/policy
      - hrp_pipeline/encoders
      - hrp_pipeline/training.py
      - hrp_pipeline/precision.py
      - hrp_pipeline/images.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/config.py
      - hrp_pipeline/data.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/sim/__init__.py
      - hrp_pipeline/sim/config.py
      - hrp_pipeline/sim/metaworld_env.py
      - hrp_pipeline/sim/state.py
      - hrp_pipeline/references.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
    params:
      - threads
      - policy
      - sim.tasks
    outs:
      - models/policies/${item.encoder}/seed-${item.seed}
  # Reference rows, from the same demos and starts: no image (proprio), a random encoder (random).
  train_reference:
    matrix:
      reference: ${sim.references}
      seed: ${seeds}
    cmd: hrp-pipeline train-policy --params params.yaml --encoder models/base --reference ${item.reference} --seed ${item.seed} --demos data/demos --out models/policies/${item.reference}/seed-${item.seed}
    deps:
      - models/base
      - data/demos
      - stages/train_policy.py
      - hrp_pipeline/policy
      - hrp_pipeline/encoders
      - hrp_pipeline/training.py
      - hrp_pipeline/precision.py
      - hrp_pipeline/images.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/config.py
      - hrp_pipeline/data.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/sim/__init__.py
      - hrp_pipeline/sim/config.py
      - hrp_pipeline/sim/metaworld_env.py
      - hrp_pipeline/sim/state.py
      - hrp_pipeline/references.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
    params:
      - threads
      - policy
      - sim.tasks
    outs:
      - models/policies/${item.reference}/seed-${item.seed}
  evaluate:
    cmd: hrp-pipeline evaluate --params params.yaml --encoder base=models/base --encoder hrp=models/hrp --policies models/policies --metrics metrics/eval.json --paired metrics/eval_paired.json --plot-rows metrics/eval_episodes.json --chart reports/eval.png --gifs reports/rollouts
    deps:
      - models/policies
      - models/base
      - models/hrp
      - stages/evaluate.py
      - hrp_pipeline/evaluation.py
      - hrp_pipeline/rollouts.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
      - hrp_pipeline/sim
      - hrp_pipeline/policy
      - hrp_pipeline/precision.py
      - hrp_pipeline/images.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/config.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/data.py
      - hrp_pipeline/encoders
      - hrp_pipeline/rendering.py
      - hrp_pipeline/training.py
      - hrp_pipeline/references.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
    params:
      - threads
      - sim.tasks
      - sim.camera
      - sim.image_size
      - sim.eval_episodes
      - sim.eval_batch
      - sim.horizon
      - sim.references
      - sim.seed
      - sim.workers
      - seeds
    metrics:
      - metrics/eval.json:
          cache: false
      - metrics/eval_paired.json:
          cache: false
    plots:
      - metrics/eval_episodes.json:
          x: task
          y: success
          template: bar_horizontal
          cache: false
    outs:
      - reports/eval.png:
          cache: false
      - reports/rollouts
  # What each frozen embedding knows about where things are: ridge read-outs, folded by episode.
  probe:
    cmd: hrp-pipeline probe --params params.yaml --encoder base=models/base --encoder hrp=models/hrp --demos data/demos --metrics metrics/probe.json
    deps:
      - models/base
      - models/hrp
      - data/demos
      - stages/probe.py
      - hrp_pipeline/probe.py
      - hrp_pipeline/sim/state.py
      - hrp_pipeline/policy
      - hrp_pipeline/encoders
      - hrp_pipeline/precision.py
      - hrp_pipeline/images.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/data.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/sim/__init__.py
      - hrp_pipeline/sim/config.py
      - hrp_pipeline/sim/metaworld_env.py
      - hrp_pipeline/training.py
      - hrp_pipeline/references.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
    params:
      - threads
      - probe
      - policy.embed_bf16
      - sim.tasks
    metrics:
      - metrics/probe.json:
          cache: false
  # The experiments of this baseline side by side (rows as `dvc exp show` lists them, read from
  # git), in the paper's layout. It prints every param of every row, so it lists them all.
  report:
    cmd: hrp-pipeline report --params params.yaml --out reports/results.md --labels data/labels --clips data/clips --eval-chart reports/eval.png
    deps:
      - metrics/eval.json
      - metrics/eval_paired.json
      - metrics/labels_qa.json
      - metrics/probe.json
      - reports/eval.png
      - data/labels
      - data/clips
      - stages/report.py
      - hrp_pipeline/report.py
      - hrp_pipeline/evaluation.py
      - hrp_pipeline/rollouts.py
      - hrp_pipeline/hashing.py
      - hrp_pipeline/imports.py
      - hrp_pipeline/sim/paired.py
      - hrp_pipeline/sim/state.py
      - hrp_pipeline/viz.py
      - hrp_pipeline/__init__.py
      - hrp_pipeline/config.py
      - hrp_pipeline/contract.py
      - hrp_pipeline/data.py
      - hrp_pipeline/encoders
      - hrp_pipeline/images.py
      - hrp_pipeline/parallel.py
      - hrp_pipeline/policy
      - hrp_pipeline/precision.py
      - hrp_pipeline/rendering.py
      - hrp_pipeline/sim/__init__.py
      - hrp_pipeline/sim/config.py
      - hrp_pipeline/sim/evaluate.py
      - hrp_pipeline/sim/experts.py
      - hrp_pipeline/sim/metaworld_env.py
      - hrp_pipeline/training.py
      - hrp_pipeline/references.py
      - stages/__init__.py
      - stages/common.py
      - hrp_pipeline/threads.py
      - hrp_pipeline/atomic.py
      - hrp_pipeline/zarr_stores.py
      - hrp_pipeline/checkpoint_files.py
    params:
      - future_offset
      - lambda_ct
      - lambda_hand
      - lambda_obj
      - finetune_scheme
      - seeds
      - ingest
      - detect
      - extract
      - encoder
      - pretrain
      - sim
      - policy
      - probe
    outs:
      - reports/results.md:
          cache: false
      - reports/results-experiments.png:
          cache: false
      - reports/results-labels.png:
          cache: false
