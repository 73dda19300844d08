# Build the example program (and a shared library) from the exported C.
CFLAGS ?= -O2

example: main.c @NAME@.c @NAME@.h
	$(CC) $(CFLAGS) -o $@ main.c @NAME@.c -lm

lib@NAME@.so: @NAME@.c @NAME@.h
	$(CC) $(CFLAGS) -fPIC -shared -o $@ @NAME@.c -lm

run: example
	./example @NAME@_data.txt

clean:
	rm -f example lib@NAME@.so

.PHONY: run clean
