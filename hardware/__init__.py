"""Hardware-in-the-loop adapter: takes the plant's place and drives a real encoder and DAQ."""
