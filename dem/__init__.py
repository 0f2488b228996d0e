"""rodshear dem package."""
