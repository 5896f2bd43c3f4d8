"""The force estimate e_f of Eq. 2: external (zenoh) or the built-in observer."""
