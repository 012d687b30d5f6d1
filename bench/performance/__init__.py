"""Performance: time, CPU and memory of the loop, the daemon, the recorder and the offline tools."""
