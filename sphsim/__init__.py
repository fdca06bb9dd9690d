"""sphsim: a fast, honest SPH fluid simulator for the command line."""

__version__ = "0.1.0"
