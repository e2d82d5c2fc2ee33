"""Decode: cantools' model compiled once, applied per frame or per batch, with validity checks."""
from .compiled import CompiledMessage, CompiledSignal, compile_database, compile_message
from .decoder import DecodedFrame, Decoder, DecodeStats, MessageColumns, REASONS

__all__ = ["CompiledMessage", "CompiledSignal", "compile_database", "compile_message", "DecodedFrame",
           "Decoder", "DecodeStats", "MessageColumns", "REASONS"]
