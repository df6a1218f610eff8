#include "ihmpc_data.h"

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define HEADER_BYTES 32
#define ENTRY_BYTES 32
#define NAME_BYTES 20

typedef struct {
    char name[NAME_BYTES + 1];
    int rows, cols;
    const double* values;
} entry;

struct ihmpc_data {
    int n;
    entry* entries;
    double* values; /* aligned copy of the data section */
};

static uint32_t le32(const unsigned char* p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint64_t le64(const unsigned char* p) { return (uint64_t)le32(p) | (uint64_t)le32(p + 4) << 32; }

/* CRC-32 of IEEE 802.3 (reflected polynomial 0xEDB88320), the value of zlib.crc32 */
static uint32_t crc32_ieee(const unsigned char* p, size_t n) {
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

static double le_double(const unsigned char* p) {
    uint64_t bits = le64(p);
    double v;
    memcpy(&v, &bits, sizeof v);
    return v;
}

ihmpc_data* ihmpc_data_parse(const void* image, size_t length, char* err, size_t errlen) {
    const unsigned char* b = (const unsigned char*)image;
    if (length < HEADER_BYTES) {
        snprintf(err, errlen, "truncated: %zu bytes, shorter than the %d-byte header", length, HEADER_BYTES);
        return NULL;
    }
    if (memcmp(b, "IHMPCDAT", 8) != 0) {
        snprintf(err, errlen, "not an IHMPC design file (bad magic)");
        return NULL;
    }
    uint32_t version = le32(b + 8), n = le32(b + 12), crc = le32(b + 24);
    uint64_t body_len = le64(b + 16);
    if (version != IHMPC_DATA_VERSION) {
        snprintf(err, errlen, "unsupported version %u (this runtime reads %d)", version, IHMPC_DATA_VERSION);
        return NULL;
    }
    if (body_len != length - HEADER_BYTES) {
        snprintf(err, errlen, "truncated: header says %llu body bytes, file has %zu", (unsigned long long)body_len,
                 length - HEADER_BYTES);
        return NULL;
    }
    const unsigned char* body = b + HEADER_BYTES;
    if (crc32_ieee(body, (size_t)body_len) != crc) {
        snprintf(err, errlen, "checksum mismatch: the file is corrupt");
        return NULL;
    }
    if ((uint64_t)n * ENTRY_BYTES > body_len) {
        snprintf(err, errlen, "corrupt: %u entries do not fit in %llu bytes", n, (unsigned long long)body_len);
        return NULL;
    }
    size_t n_values = (size_t)(body_len - (uint64_t)n * ENTRY_BYTES) / 8;
    const unsigned char* data = body + (size_t)n * ENTRY_BYTES;
    ihmpc_data* d = calloc(1, sizeof *d);
    if (d) d->entries = calloc(n ? n : 1, sizeof(entry));
    if (d && d->entries) d->values = malloc((n_values ? n_values : 1) * sizeof(double));
    if (!d || !d->entries || !d->values) {
        ihmpc_data_free(d);
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    for (size_t i = 0; i < n_values; i++) d->values[i] = le_double(data + 8 * i);
    d->n = (int)n;
    for (uint32_t k = 0; k < n; k++) {
        const unsigned char* e = body + (size_t)k * ENTRY_BYTES;
        entry* t = &d->entries[k];
        memcpy(t->name, e, NAME_BYTES);
        t->name[NAME_BYTES] = '\0';
        uint32_t rows = le32(e + 20), cols = le32(e + 24), off = le32(e + 28);
        if ((uint64_t)off + (uint64_t)rows * cols > n_values) {
            snprintf(err, errlen, "corrupt: entry '%s' (%ux%u at %u) runs past the data", t->name, rows, cols, off);
            ihmpc_data_free(d);
            return NULL;
        }
        t->rows = (int)rows;
        t->cols = (int)cols;
        t->values = d->values + off;
    }
    return d;
}

ihmpc_data* ihmpc_data_load(const char* path, char* err, size_t errlen) {
    FILE* f = fopen(path, "rb");
    if (!f) {
        snprintf(err, errlen, "cannot open design file '%s'", path);
        return NULL;
    }
    size_t cap = 1 << 16, len = 0;
    unsigned char* buf = malloc(cap);
    size_t got;
    while (buf && (got = fread(buf + len, 1, cap - len, f)) > 0) {
        len += got;
        if (len == cap) {
            unsigned char* bigger = realloc(buf, cap * 2);
            if (!bigger) free(buf);
            buf = bigger;
            cap *= 2;
        }
    }
    fclose(f);
    if (!buf) {
        snprintf(err, errlen, "out of memory reading '%s'", path);
        return NULL;
    }
    char why[200];
    ihmpc_data* d = ihmpc_data_parse(buf, len, why, sizeof why);
    free(buf);
    if (!d) snprintf(err, errlen, "design file '%s': %s", path, why);
    return d;
}

void ihmpc_data_free(ihmpc_data* d) {
    if (!d) return;
    free(d->entries);
    free(d->values);
    free(d);
}

const double* ihmpc_data_get(const ihmpc_data* d, const char* name, int* rows, int* cols) {
    for (int k = 0; k < d->n; k++) {
        if (strcmp(d->entries[k].name, name) == 0) {
            if (rows) *rows = d->entries[k].rows;
            if (cols) *cols = d->entries[k].cols;
            return d->entries[k].values;
        }
    }
    return NULL;
}
