"""The asyncio service and its pure supervisor (mission and failsafes)."""
