"""The lab: experiments on the simulated testbed (Table II), benchmarks against named
baselines and the figures they plot; run from the command line (``tendril experiment``,
``tendril bench …``), never behind the console's server."""
