"""Service calls that survive a dropped response.

Fast DDS gives a server 100 ms to match a client's response reader; a client whose node has just been
created (or a server that has just started) can lose the response although the request was handled
("failed to send response (timeout)" in the server's log).  A request that reads and changes nothing is
therefore sent again; any other request is sent once (sending a reset or a step twice would do it twice).
"""
from __future__ import annotations

import time
from collections.abc import Callable

#: requests that may be sent again: they read and change nothing
READ_ONLY_REQUESTS = ('ListParameters_Request', 'DescribeParameters_Request', 'GetParameters_Request',
                      'GetParameterTypes_Request')
#: sendings of a read-only request within one timeout
READ_ONLY_ATTEMPTS = 4


def call(client, request, wait: Callable[[object, float], bool], timeout: float):
    """The response to ``request`` within ``timeout`` s, or None.  ``wait(future, seconds)`` spins until
    the future is done (True) or the seconds pass (False).  A read-only request (``READ_ONLY_REQUESTS``)
    is sent again after each ``timeout / READ_ONLY_ATTEMPTS`` without an answer."""
    attempts = READ_ONLY_ATTEMPTS if type(request).__name__ in READ_ONLY_REQUESTS else 1
    end = time.monotonic() + timeout
    for i in range(attempts):
        future = client.call_async(request)
        left = end - time.monotonic()
        if wait(future, left if i == attempts - 1 else min(left, timeout / attempts)):
            return future.result()
        client.remove_pending_request(future)
    return None
