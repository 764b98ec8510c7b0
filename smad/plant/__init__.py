"""Wire physics: thermal (5.9-5.10), phase fraction (5.12), resistance (5.6-5.8), strain, environment."""
