"""Interoperability with the tools our users already run: openpi's websocket policy
protocol (`openpi_protocol`, `msgpack_numpy`) and LeRobot's dataset format (`lerobot`).

Nothing here opens a socket or a web framework: the wire format and the request
contract are plain data; the client lives in `policy/remote.py`, the server in
`server/policy_server.py`.
"""
