"""Sample logs and the script that makes them."""
