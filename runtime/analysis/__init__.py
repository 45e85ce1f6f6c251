"""Analysis on top of the simulator: the command line (`cli`, `python -m runtime`), robustness sweeps
(`sweep`) and figures (`figures`)."""
