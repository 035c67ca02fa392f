"""The generic law of the paper: linear subsystem (eqs 2-3, 5), NPGMV (eqs 7, 20, 33-46) and the
Kalman filter and predictor (eqs 9-10), with the step plan that decides how a sample is solved
(step_plan.py). It knows no robot, no Pinocchio and no configuration: a bad argument raises
`BadArgument` naming the argument (errors.py), and the scenario layer names the user's key."""
