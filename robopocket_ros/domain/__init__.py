"""Domain types every part shares: a frame and its observation, episode events, trajectories
and foresight, actions, the camera model, verdicts; and the root of the error tree."""
