"""Scraping runs: the full vial-scraping procedure behind a robot interface."""
