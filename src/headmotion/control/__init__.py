"""What runs on the device every sample: motion and force controllers, the DOB, the cascade."""
