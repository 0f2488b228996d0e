"""rodshear imaging package."""
