"""The benchmarks behind the README's numbers; ``cosim bench`` runs them (:mod:`cosim.commands.bench`).

- :mod:`.solver`: our PMP solver against solve_bvp and CasADi SQP, scaling, many starts;
- :mod:`.table3`: the paper's Table 3 side by side, every run logged, Figures 2-6;
- :mod:`.stability`: Section 5's terminal-weight sweep;
- :mod:`.common`: what the tables share (methods by name, a timed closed loop, the machine header).
"""
import os

# One BLAS thread, set before numpy loads OpenBLAS: its worker threads made SLSQP 7x slower
# on these tiny problems on a busy 2-core machine (spinning workers).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
