//! The game bridge: a TCP server that hosts one game instance, and the client actors use.
//! Frames are a 4-byte big-endian length followed by one `rally.game.v1` protobuf message.
