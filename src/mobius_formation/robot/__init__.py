"""Running the controller on robots (sampled-data loop, transports, simulated fleet)."""
