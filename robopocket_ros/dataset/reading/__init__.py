"""Reading episodes back: frames, the AR replay trajectory, bag replay, the pairing of a rig
take's arms, training samples (``samples`` imports torch)."""
