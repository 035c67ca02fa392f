"""The generic law of the paper: linear subsystem (eqs 2-3, 5), NPGMV (eqs 7, 20, 33-46) and the
Kalman filter and predictor (eqs 9-10). It knows no robot, no Pinocchio and no configuration."""
