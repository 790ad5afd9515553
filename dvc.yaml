# The pipeline, in the order the data flows. Each stage is a `hrp-pipeline` command; it lists
# its own code under deps and exactly the params it reads.
stages:
  ingest:
    cmd: hrp-pipeline ingest --params params.yaml --out data/clips
    deps:
      - stages/ingest.py
      - hrp_pipeline/ingest
      - hrp_pipeline/contract.py
      - hrp_pipeline/config.py
    params:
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
    params:
      - detect
    outs:
      - data/detections
    metrics:
      - metrics/detect.json:
          cache: false
