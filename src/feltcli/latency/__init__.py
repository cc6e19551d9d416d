"""`felt latency`: the RGB and tactile latencies measured from the recordings (docs/latency.md)."""
