"""Stage 4: the reference problems and the accuracy metrics of their runs."""
