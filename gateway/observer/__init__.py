"""The estimator: the observer file, the runtime observer and its adaptation bank, the
compiled kernel, bridging over lost samples, the damper's asymmetry."""
