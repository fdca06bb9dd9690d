"""Measuring the solver: its speed against particle count (speed, the `sphsim bench`
command) and its accuracy on reference problems (metrics: functions of particle arrays, and
the runners of the shipped validation scenes)."""
