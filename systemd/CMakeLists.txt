# systemd/: the unit, its example drop-ins, the sysusers and tmpfiles snippets and the
# documented example configuration; nothing to build. The installed unit names the installed
# paths (configure with -DCMAKE_INSTALL_PREFIX=/usr -DCMAKE_INSTALL_SYSCONFDIR=/etc for the
# layout a package has: /usr/bin/contourd, /etc/contourd/contourd.toml).
set(CONTOURD_INSTALL_SYSTEMDUNITDIR lib/systemd/system CACHE STRING
    "Where the systemd unit is installed, relative to the prefix")
set(CONTOURD_INSTALL_SYSUSERSDIR lib/sysusers.d CACHE STRING
    "Where the sysusers.d snippet is installed, relative to the prefix")
set(CONTOURD_INSTALL_TMPFILESDIR lib/tmpfiles.d CACHE STRING
    "Where the tmpfiles.d snippet is installed, relative to the prefix")

file(READ contourd.service _unit)
string(REPLACE "/usr/bin/contourd" "${CMAKE_INSTALL_FULL_BINDIR}/contourd" _unit "${_unit}")
string(REPLACE "/etc/contourd/" "${CMAKE_INSTALL_FULL_SYSCONFDIR}/contourd/" _unit "${_unit}")
file(GENERATE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/contourd.service CONTENT "${_unit}")
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS contourd.service)

install(FILES ${CMAKE_CURRENT_BINARY_DIR}/contourd.service
        DESTINATION ${CONTOURD_INSTALL_SYSTEMDUNITDIR})
install(FILES contourd.sysusers DESTINATION ${CONTOURD_INSTALL_SYSUSERSDIR} RENAME contourd.conf)
install(FILES contourd.tmpfiles DESTINATION ${CONTOURD_INSTALL_TMPFILESDIR} RENAME contourd.conf)
# The drop-ins are examples to copy into /etc/systemd/system/contourd.service.d/, not active.
install(FILES dropins/unix-only.conf dropins/can.conf
        DESTINATION ${CMAKE_INSTALL_DATADIR}/doc/contourd/systemd-dropins)
# The example configuration, as the unit's --config; an edited one is kept by package managers
# (a conffile), not by cmake --install, which overwrites it.
install(FILES contourd.toml DESTINATION ${CMAKE_INSTALL_SYSCONFDIR}/contourd)
