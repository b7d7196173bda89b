"""Real autopilot SITL (ArduCopter SITL, PX4 SIH) as a test target: start one in a private
network namespace, fly it with the simulated servo chain and the companion, score the hold
against the SITL's own ground truth (simulator-side code: never imported by runtime code).

Modules: ``netns`` (run inside ``unshare -n``), ``clock`` (FC clock → host clock from
TIMESYNC), ``autopilots`` (start/stop a SITL, its links), ``truth`` (dataflash / ULog ground
truth), ``flight`` (the ground station's script), ``score`` (the hold against truth),
``run`` (one flight; ``python -m sitl.real``).
"""
