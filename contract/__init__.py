"""What the stages hand each other, and nothing else: the layouts of the compiled functions
(`layouts`), the library's manifest and source hash (`manifest`), the graph file's format and reader
(`graphfile`), atomic writes (`atomic`). Standard library, numpy and h5py only; no casadi, no
controller: model/ and codegen/ write these products, graphbuild/ and runtime/ read them.
"""
