"""Stage 2, the solver: the particle state and its neighbour lists (layout, grid), the passes
a step is made of (grid, forces, eos, integrator, simd), the step assembled from them
(stepper), compiling it (precompile), and the run loop with the time step and the stability
watch (simulation)."""
