"""simscenes package."""
