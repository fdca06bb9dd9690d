"""Measuring the solver: its speed against particle count (speed, the `sphsim bench`
command) and the speed/accuracy trade (`--accuracy`: the reference problems of
sphsim.accuracy, run through the sweep machinery)."""
