"""Encoders for the robot: the base encoder (MAE, random or a public checkpoint) and HRP fine-tuning."""
