"""The world and the harness of moc-sim: scenario, terrain, MuJoCo world, camera, sensors, CAN link,
co-simulation, telemetry, reports, campaigns and the command line."""
