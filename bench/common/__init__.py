"""What the benchmarks share: the feed harness, the fault runner, a child's own resident memory."""
