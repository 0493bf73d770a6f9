"""One-off measurements: throughput against the machine's peak, agent timings, the information-gain
diagnostic."""
