"""What a run read back from its file shows: movies and stills off-screen (render), the fluid
surface (surface), VTK and mesh files for other tools (export), the probes' tables and plots
(probes)."""
