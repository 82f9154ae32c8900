"""Recording episodes: which messages belong to which take (the recorder), the episode
writer and the TF it derives, crash recovery, the writable data root."""
