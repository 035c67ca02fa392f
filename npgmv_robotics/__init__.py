"""npgmv_robotics: the Nonlinear Predictive GMV controller of Grimble & Majecki on Pinocchio arms."""

__version__ = "0.1.0"
