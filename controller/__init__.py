"""Things that decide u: the optimal control problem, automatic PMP derivation,
the TPBVP solvers, the receding-horizon controller and the direct baselines."""
