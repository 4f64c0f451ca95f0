"""Peer implementations the benchmarks compare warpvh against (not part of the package)."""
