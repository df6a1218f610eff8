/* LD_PRELOAD for tests: C++ operator delete keeps every block and fills it with 32-bit ones, so a
 * use of a freed std::shared_ptr control block finds a use count of 1 and calls through a garbage
 * vtable: the use-after-free becomes a deterministic crash instead of a rare heap corruption. */
#include <malloc.h>
#include <stddef.h>
#include <stdint.h>

static void fill(void *p, size_t n)
{
    uint32_t *w = (uint32_t *)p;
    for (size_t i = 0; i < n / sizeof *w; i++) w[i] = 1;
}

void _ZdlPvm(void *p, size_t n) /* operator delete(void*, size_t) */
{
    if (p) fill(p, n);
}

void _ZdlPv(void *p) /* operator delete(void*) */
{
    if (p) fill(p, malloc_usable_size(p));
}
