"""The reference counts the pythonfmu 0.7 wrapper gets wrong, given back by ctypes (docs/fmu.md).

- A Python exception leaving a slave method makes the wrapper return fmi2Fatal
  after releasing one reference each to the class, the instance and the log
  queue, which it releases again in fmi2FreeInstance: the host would free the
  instance twice. Every exception the slave raises on purpose first takes those
  three references (``before_raise``).
- The wrapper's findClass releases, at each instantiation, a reference to the
  slave module's dict it never took (PyModule_GetDict is borrowed); each instance
  gives one back (``after_find_class``) and the generated script pins its dict,
  else the second instantiation in a process reads a freed dict and the host aborts.

The other two work-arounds have modules of their own: ``exit_guard`` (the
interpreter state freed twice at exit) and ``host_log`` (errors dropped with
debug logging off).
"""

from __future__ import annotations

import ctypes
import sys


def take_references(*objects: object) -> None:
    """One more reference to each object, released by the wrapper later."""
    for obj in objects:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


def after_find_class(module_name: str) -> None:
    """Give back the reference to the slave module's dict that findClass released."""
    module = sys.modules.get(module_name)
    if module is not None:
        take_references(module.__dict__)


def before_raise(slave: object) -> None:
    """The references the wrapper releases when a slave method raises."""
    take_references(type(slave), slave, slave.log_queue)
