"""The C cycle's buffer (``csrc/step.c``'s CY_*, ``traction_mpc_cycle``): the per-call
inputs, its outputs, the state it copies into the step's input (x0, u_prev, y_meas, d_prev,
first) and, from ``CY_KNOTS`` on, the reference's knots (times, then F_g*, then F_p*)."""

CY_T, CY_GRASP, CY_FPHOLD, CY_FG_MAX_N, CY_FP_MAX_N, CY_NKNOTS, CY_DT, CY_TOL = range(8)
CY_U, CY_ACCEPT, CY_BEYOND, CY_STEP_S, CY_STATE, CY_KNOTS = 8, 10, 11, 12, 16, 32
