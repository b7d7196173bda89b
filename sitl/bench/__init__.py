"""The benchmarks behind `delta-companion bench NAME`, one module a bench, each measuring its
baseline in the same run: kinematics, servos, mavlink, timesync, estimators, loop, soak, fuzz;
and ``world`` (``python -m sitl.bench``: what one simulated world costs with a companion)."""

__all__: list[str] = []
