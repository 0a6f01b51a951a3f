"""What every localmap service shares: message schemas, key expressions, Zenoh setup, settings."""
