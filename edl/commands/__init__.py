"""Sub-commands of moc-sim that belong to no single subsystem."""
