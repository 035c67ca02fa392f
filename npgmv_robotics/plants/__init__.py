"""Plants: what the loop drives. `base.Plant` is the interface a simulator or a robot driver
implements; `rk4` integrates the arm's Pinocchio model, `mujoco` runs it in MuJoCo."""
