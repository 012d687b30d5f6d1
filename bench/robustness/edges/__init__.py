"""The cases of ``edge_matrix.py``, section by section: common.py (what they are made of),
estimate.py, simulate.py, design.py (with analyze) and other.py (--help, busload, compile,
demo)."""
