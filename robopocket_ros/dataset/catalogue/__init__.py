"""The data root as a catalogue: its layout and finished episodes, the index, the writer
lock, labels, delete and restore, disk usage."""
