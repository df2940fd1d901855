"""The gateway: REST API, durable storage, bus bridge and live dashboard of aisle."""
