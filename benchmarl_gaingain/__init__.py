"""benchmarl-gaingain: distributed nonlinear feedback gains (self-attention) for BenchMARL and VMAS."""

__version__ = "0.1.0"
