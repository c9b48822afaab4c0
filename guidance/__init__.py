"""Flight software of moc-sim: navigation filter and guidance law (numbers in, numbers out)."""
