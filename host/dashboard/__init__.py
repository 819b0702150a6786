"""The browser live view and control panel: a node bridging the bus to browsers over a WebSocket.

Pure parts (access rule, live state, frame encoding, path player, session video) are
separate from the adapters: the aiohttp server (server.py) and the bus node (node.py).
"""
