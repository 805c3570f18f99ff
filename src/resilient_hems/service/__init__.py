"""The live service: the controller and a house talking over MQTT (SERVICE.md)."""
