#!/bin/sh
# Create the Mosquitto password file for the accounts of config/mosquitto/acl.
#   config/mosquitto/make_passwords.sh [PASSWD_FILE]
# Passwords come from $HANDBUS_DAEMON_PASSWORD, $HANDBUS_OPERATOR_PASSWORD and
# $HANDBUS_VIEWER_PASSWORD, or are asked for. mosquitto_passwd stores salted hashes only.
set -eu
file=${1:-config/mosquitto/passwd}
: > "$file"
chmod 600 "$file"
for account in daemon operator viewer; do
    var=HANDBUS_$(echo "$account" | tr a-z A-Z)_PASSWORD
    eval "password=\${$var:-}"
    if [ -z "$password" ]; then
        printf 'password for %s: ' "$account" >&2
        stty -echo 2>/dev/null || true
        read -r password
        stty echo 2>/dev/null || true
        echo >&2
    fi
    mosquitto_passwd -b "$file" "$account" "$password"
done
# Mosquitto started as root (or as a service) reads this file as the user 'mosquitto', after
# dropping root: let that group read it, nobody else.
if [ "$(id -u)" = 0 ] && getent group mosquitto >/dev/null 2>&1; then
    chgrp mosquitto "$file"
    chmod 640 "$file"
    echo "wrote $file (accounts: daemon, operator, viewer; root:mosquitto 0640, readable by Mosquitto as a service)" >&2
else
    echo "wrote $file (accounts: daemon, operator, viewer; mode 0600: start mosquitto as this user)" >&2
fi
