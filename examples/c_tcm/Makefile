# The reference TCM: `make` builds ./c_tcm (run it as ./c_tcm vcan0); `make lib` the codec as a
# shared library (no SocketCAN, no main) for tests that call it through ctypes.
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra

c_tcm: c_tcm.c
	$(CC) $(CFLAGS) -o $@ c_tcm.c

lib: libc_tcm.so
libc_tcm.so: c_tcm.c
	$(CC) $(CFLAGS) -shared -fPIC -DC_TCM_LIB -o $@ c_tcm.c

clean:
	rm -f c_tcm libc_tcm.so
.PHONY: lib clean
