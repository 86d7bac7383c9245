"""The application: mission file, sensing map, energy model, plan generation, CLI."""
