"""The benchmarks: accuracy/, performance/, robustness/ and vcan/, each script run as
``python bench/GROUP/NAME.py`` from the repository; common/ holds what they share."""
