"""msg_schemas: the wire contract of pbetc (topics, message types, QoS, encode/decode)."""
