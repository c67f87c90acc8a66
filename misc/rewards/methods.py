"""Imports every method module so that each registers its RewardSpec (one line per
method: adding a method is its module plus a line here)."""
