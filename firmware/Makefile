# The C reference of the DSP side (docs/protocol.md) and its simulated board on a pty.
#   make                  -> rtdsp-sim
#   make BREAK=3          -> a device that breaks rule 3 (rtdsp.c's header), for conformance tests
CC ?= cc
CFLAGS ?= -std=c11 -O2 -Wall -Wextra -Werror
BREAK ?= 0

rtdsp-sim: rtdsp.c sim_main.c rtdsp.h
	$(CC) $(CFLAGS) -DRT_BREAK=$(BREAK) -o $@ rtdsp.c sim_main.c -lm

clean:
	rm -f rtdsp-sim
