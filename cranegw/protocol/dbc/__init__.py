"""The DBC protocol: cranegw's own frames, defined in a DBC file, with alive counter and CRC-8."""
