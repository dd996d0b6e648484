"""The native layer's Python side: compiled into the FMU's library (fmus/build.py turns
this file into a C string), run once per process in a private namespace.

Only the standard library; nothing here is called per FMI call.
"""


def find_class(module_name, base_name):
    """The slave class of a pythonfmu slave script: the class in the module with
    ``base_name`` (Fmi2Slave, Fmi3Slave) in its MRO and the longest MRO (pythonfmu's rule)."""
    import importlib
    import inspect

    module = importlib.import_module(module_name)
    found = [obj for obj in vars(module).values()
             if inspect.isclass(obj) and not inspect.isabstract(obj)
             and any(base.__name__ == base_name for base in obj.__mro__[1:])]
    if not found:
        raise ImportError(f"{module_name} defines no subclass of {base_name}")
    deepest = max(len(c.__mro__) for c in found)
    classes = [c for c in found if len(c.__mro__) == deepest]
    if len(classes) > 1:
        raise ImportError(f"{module_name} defines several {base_name} classes: "
                          f"{', '.join(c.__name__ for c in classes)}")
    return classes[0]


def add_path(folder):
    """``folder`` first on sys.path, once (the slave script and its packages live there)."""
    import sys

    if folder not in sys.path:
        sys.path.insert(0, folder)


def exception_text(kind, value, tb):
    """What the host's log shows for an exception: a refusal's message, else the traceback."""
    if getattr(kind, "load_refusal", False):
        return str(value)
    import traceback

    return "".join(traceback.format_exception(kind, value, tb)).rstrip()
