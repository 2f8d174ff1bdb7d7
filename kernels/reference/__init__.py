"""NumPy reference twins of every magwarp Warp kernel.

These modules import only NumPy and the standard library. They define the behaviour the
Warp kernels must reproduce (the tests compare both on random inputs), and they are the
implementation used by code that runs without Warp, such as the deploy runtime.
"""
