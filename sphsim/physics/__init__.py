"""The physical terms, each defined once, as the small jitted functions the solver's passes
call: smoothing kernels (kernels), and the energy a state holds (energy)."""
