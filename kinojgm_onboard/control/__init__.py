"""Control: the GP residual model and the MPC."""
