"""adaptive package."""
