"""The closed loop: the controller interface, ruckig references, and `simulate` (any controller
against any plant, with the loop's saturation, actuation delay and measurement noise). It imports
no Pinocchio and knows no controller's insides."""
