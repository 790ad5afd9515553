"""MetaWorld v3 simulation: rendering envs with the CortexBench camera, scripted expert demos."""
