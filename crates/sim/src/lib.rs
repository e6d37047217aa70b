//! edf-sim: Procedural pick-and-place scenes, simulated depth cameras, scripted demonstrations and the rapier floating-gripper evaluator.
