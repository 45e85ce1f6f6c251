"""The control core a robot's process imports: the compiled model (`model`), feasibility checks in it
(`feasibility`), the graph-following controller (`controller`) and its level-2/3 search
(`replanning`). numpy, h5py and ctypes only; no simulator, no matplotlib."""
