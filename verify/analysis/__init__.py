"""Results read: statistics, the audit, the gate, terminal summaries."""
