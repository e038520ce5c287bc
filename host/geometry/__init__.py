"""The arm's geometry: kinematics, workspace, targets, quintic trajectories, their plots."""
