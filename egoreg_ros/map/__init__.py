"""The localization map: building, storing and loading it."""
