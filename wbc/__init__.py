"""prong whole-body control: pinocchio model, estimator, tasks, 5-level HQP and the control loop."""
