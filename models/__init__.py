"""MJCF models of moc-sim (MuJoCo Menagerie layout), shipped as package data."""
