"""The bus: message types (messages.py) and the Zenoh adapter (zenoh_bus.py)."""
