"""granbeam virtual shaker rig: instruments as Zenoh nodes, recorded to MCAP."""
