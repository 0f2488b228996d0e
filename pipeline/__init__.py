"""rodshear pipeline package."""
