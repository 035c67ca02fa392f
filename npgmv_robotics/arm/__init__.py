"""The arm: the Pinocchio model and its checks, W_1k, NPGMV wired to an arm, and the baselines
(PD, computed torque, crocoddyl NMPC)."""
