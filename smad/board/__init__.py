"""The Board interface and its backends (virtual, serial, CAN), the protocol codecs, the mock board."""
