# Types of build_info.py, which CMake writes at build time (native/build_info.py.in).
ISA: str
CPU_FLAGS: tuple[str, ...]
COMPILER: str
