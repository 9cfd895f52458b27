"""Peer implementations of the headmotion closed loop, one module per library.

``common`` holds what every peer shares: the loop's numbers read from a headmotion scenario, and
the nonlinear block math transcribed from the compiled kernel into plain Python. Each peer module
wraps that math in its own library's blocks and runs it with its own simulation loop.
"""
