# Builds the exported controller and its harnesses (headmotion export-c).
# -ffp-contract=off: no fused multiply-add, so the C computes the numba core's numbers bit for
# bit (LLVM, under numba, does not contract either).
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic -ffp-contract=off
LDLIBS = -lm

all: hm_replay hm_bench hm_rt

hm_replay: hm_replay.c headmotion_controller.c headmotion_controller.h
	$(CC) $(CFLAGS) -o $@ hm_replay.c headmotion_controller.c $(LDLIBS)

hm_bench: hm_bench.c headmotion_controller.c headmotion_controller.h
	$(CC) $(CFLAGS) -o $@ hm_bench.c headmotion_controller.c $(LDLIBS)

hm_rt: hm_rt.c hm_wire.c hm_wire.h headmotion_controller.c headmotion_controller.h
	$(CC) $(CFLAGS) -o $@ hm_rt.c hm_wire.c headmotion_controller.c $(LDLIBS)

# per-function stack use and the call graph (gcc): headmotion_controller.su, .ci
stack-usage: headmotion_controller.c headmotion_controller.h
	$(CC) $(CFLAGS) -fstack-usage -fcallgraph-info=su -c -o headmotion_controller.o headmotion_controller.c

clean:
	rm -f hm_replay hm_bench hm_rt *.o *.su *.ci

.PHONY: all clean stack-usage
