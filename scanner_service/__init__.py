"""The scanner service: SCIP 2.0 codec, pyserial driver, emulator and Zenoh publisher."""
