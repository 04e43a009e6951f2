"""Direct access to the importer's fmi2CallbackLogger from inside a pythonfmu slave.

pythonfmu 0.7's wrapper passes every queued message through ``PyLogger::log``,
which drops it unless the master turned debug logging on (Logger.hpp filters on
``debugLogging_``). FMI 2.0 makes only *debug* logging optional: a master that
instantiates with loggingOn = false must still learn why a call failed. The
wrapper hands the slave the address of its logger object (keyword ``logger``);
this module reads the host's ``fmi2CallbackFunctions`` from it and calls the
host's logger directly for messages the wrapper would drop.

The object is the wrapper's ``Fmi2Logger`` (Itanium C++ ABI, libstdc++ new
std::string): vtable pointer, ``bool debugLogging_``, ``std::string
instanceName_``, ``std::vector<std::string> categories_``, then the
``const fmi2CallbackFunctions*``. The layout is verified against the instance
name before anything else is read; if it does not match (another wrapper
build), ``HostLogger.attach`` returns None and messages go through the queue only.
"""

from __future__ import annotations

import ctypes
import sys

_DEBUG_FLAG = 8  # bool debugLogging_
_NAME = 16  # std::string: char* data, size_t size, char buffer[16]
_CALLBACKS = 72  # const fmi2CallbackFunctions* after the 24-byte vector at 48
_SSO_CAPACITY = 15

# void fmi2CallbackLogger(fmi2ComponentEnvironment, fmi2String instanceName,
#                         fmi2Status, fmi2String category, fmi2String message, ...)
_LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                           ctypes.c_char_p)


class _Callbacks(ctypes.Structure):
    _fields_ = [("logger", ctypes.c_void_p), ("allocateMemory", ctypes.c_void_p),
                ("freeMemory", ctypes.c_void_p), ("stepFinished", ctypes.c_void_p),
                ("componentEnvironment", ctypes.c_void_p)]


class HostLogger:
    """The host's logger callback and the wrapper's debug-logging flag."""

    def __init__(self, address: int, instance_name: bytes, callbacks: _Callbacks) -> None:
        self._flag = ctypes.c_bool.from_address(address + _DEBUG_FLAG)
        self._name = instance_name
        self._environment = callbacks.componentEnvironment
        self._call = _LOGGER(callbacks.logger)

    @classmethod
    def attach(cls, address: object, instance_name: str) -> HostLogger | None:
        """The host logger behind the wrapper's logger object at ``address``, or
        None when the layout does not check out (nothing is called then)."""
        if not sys.platform.startswith("linux") or not isinstance(address, int) or address <= 0:
            return None
        name = instance_name.encode()
        try:
            data = ctypes.c_void_p.from_address(address + _NAME).value
            size = ctypes.c_size_t.from_address(address + _NAME + 8).value
            if size != len(name):
                return None
            if size <= _SSO_CAPACITY and data != address + _NAME + 16:
                return None  # a short name lives in the object itself
            if ctypes.string_at(data, size) != name:
                return None
            pointer = ctypes.c_void_p.from_address(address + _CALLBACKS).value
            if not pointer:
                return None
            callbacks = _Callbacks.from_address(pointer)
            if not callbacks.logger:
                return None
            return cls(address, name, callbacks)
        except (ValueError, OSError):
            return None

    @property
    def debug_logging(self) -> bool:
        """Whether the wrapper forwards queued messages (the master's loggingOn)."""
        return bool(self._flag.value)

    def send(self, status: int, category: str, message: str) -> None:
        """Call the host's logger now (the message is a printf format there: % is escaped)."""
        text = message.replace("%", "%%").encode("utf-8", "replace")
        self._call(self._environment, self._name, int(status), category.encode(), text)
