"""The regrasp station (pydrake): UR10e + RG6 models, the prior as a LeafSystem, grasps, feasibility planning, exploratory regrasps, the demo."""
