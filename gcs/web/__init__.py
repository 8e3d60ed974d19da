"""The live map in the browser: an aiohttp server in the flight's own asyncio loop.

``encode`` turns plain arrays into the compact messages the page reads, ``access`` holds the
address and token rules, ``live`` observes a ``SwarmFlight`` between ticks, ``replay`` turns a
recorded run into the same page's data and ``server`` serves it all; ``static/`` is the page.
Nothing here runs inside a control tick: the flight only keeps its last command for us.
"""
