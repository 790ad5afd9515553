"""The ``extract`` stage: affordance labels (contact, future wrist, active object) from clips + detections."""
