"""Development tools, not installed with cranegw: test and benchmark harnesses, the reference-doc generator."""
