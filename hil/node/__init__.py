"""The pure protocol nodes, one per side: frames and time in, frames out; no socket, no clock."""
