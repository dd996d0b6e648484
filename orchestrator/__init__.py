"""Co-simulation master, command line and the paper's comparison."""
