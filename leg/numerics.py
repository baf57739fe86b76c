"""The integrator's numerical settings, importable without the compiled model (the session
config's defaults name them, and a stimulator or a recorder reads that config)."""

DEFAULT_MAX_STEP = 2.5e-3
"""Largest RK4 step, s; steps are shortened to land on every sample (4 steps per 10 ms).
2.5 ms keeps stimulated 60 s trials within 1.4e-5 rad of DOP853 at rtol 1e-10, also with the
knee driven into its steep extension stiffness by 0.8-1.0 quadriceps stimulation (worst of
24 trials; 3.3 ms steps reached 1.7e-5 rad, 5 ms 5.6e-5). benchmarks/bench_leg.py prints the
error, tests/test_integration.py checks 1e-4 rad."""
