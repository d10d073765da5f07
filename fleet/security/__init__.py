"""Trust on the bus: the role table and ACL, the fleet CA and credentials, their Zenoh configs."""
